"""Signing in: argon2 hashes, session cookies, CSRF, API tokens, login rate limit, users admin
(without login: tests/auth/test_no_auth.py)."""

from __future__ import annotations

from fastapi.testclient import TestClient
from sqlmodel import Session, select

from app.config import Settings
from app.db import engine_for
from app.models import ApiToken, User
from app.services.accounts import ensure_first_admin
from tests.support.accounts import bearer

PASSWORD = "correct horse battery"


def sign_in(client: TestClient, name: str, password: str = PASSWORD):  # type: ignore[no-untyped-def]
    return client.post("/api/auth/login", json={"name": name, "password": password})


def test_passwords_and_tokens_are_hashed_at_rest(settings: Settings, tokens: dict[str, str]) -> None:
    with Session(engine_for(settings.db_url)) as session:
        user = session.exec(select(User).where(User.name == "viewer-user")).one()
        stored = [t.token_hash for t in session.exec(select(ApiToken)).all()]
    assert user.password_hash.startswith("$argon2id$") and PASSWORD not in user.password_hash  # type: ignore[union-attr]
    assert not set(tokens.values()) & set(stored)


def test_login_sets_httponly_lax_cookie_and_session_works(anon: TestClient) -> None:
    response = sign_in(anon, "reviewer-user")
    assert response.status_code == 200, response.text
    cookies = response.headers.get_list("set-cookie")
    session_cookie = next(c for c in cookies if c.startswith("knots_session="))
    assert "HttpOnly" in session_cookie and "SameSite=lax" in session_cookie.replace("Lax", "lax")
    assert "Secure" not in session_cookie  # plain http on loopback
    assert anon.get("/api/auth/me").json() == {
        "id": anon.get("/api/auth/me").json()["id"],
        "name": "reviewer-user",
        "role": "reviewer",
        "via": "session",
    }


def test_cookie_is_secure_over_tls(app, tokens: dict[str, str]) -> None:  # type: ignore[no-untyped-def]
    with TestClient(app, base_url="https://testserver") as client:
        response = sign_in(client, "admin-user")
    assert response.status_code == 200
    assert all("Secure" in c for c in response.headers.get_list("set-cookie"))


def test_state_changing_cookie_request_needs_csrf_token(anon: TestClient, survey: dict) -> None:  # type: ignore[type-arg]
    csrf = sign_in(anon, "reviewer-user").json()["csrf_token"]
    pair_id = anon.get(f"/api/surveys/{survey['id']}/pairs").json()["data"][0]["id"]
    body = {"modality": "sonar", "cls": "pot", "x0": 10, "y0": 20, "x1": 20, "y1": 40}
    refused = anon.post(f"/api/pairs/{pair_id}/boxes", json=body)
    assert refused.status_code == 403 and "CSRF" in refused.json()["detail"]
    forged = anon.post(f"/api/pairs/{pair_id}/boxes", json=body, headers={"X-CSRF-Token": "guess"})
    assert forged.status_code == 403
    made = anon.post(f"/api/pairs/{pair_id}/boxes", json=body, headers={"X-CSRF-Token": csrf})
    assert made.status_code == 201, made.text
    assert anon.cookies.get("knots_csrf") == csrf  # the cookie the pages' script echoes


def test_api_token_needs_no_csrf_and_revoked_token_is_refused(
    anon: TestClient, tokens: dict[str, str]
) -> None:
    made = anon.post("/api/auth/tokens", json={"name": "nightly export"}, headers=bearer(tokens["viewer"]))
    assert made.status_code == 201
    new = made.json()["token"]
    assert anon.get("/api/auth/me", headers=bearer(new)).json()["name"] == "viewer-user"
    listed = anon.get("/api/auth/tokens", headers=bearer(new)).json()
    assert [t["name"] for t in listed] == ["tests", "nightly export"] and "token" not in listed[0]
    assert anon.delete(f"/api/auth/tokens/{made.json()['id']}", headers=bearer(new)).status_code == 204
    assert anon.get("/api/auth/me", headers=bearer(new)).status_code == 401
    assert anon.get("/api/auth/me", headers={"Authorization": "Basic abc"}).status_code == 401


def test_logout_ends_the_session(anon: TestClient) -> None:
    csrf = sign_in(anon, "viewer-user").json()["csrf_token"]
    assert anon.post("/api/auth/logout", headers={"X-CSRF-Token": csrf}).status_code == 204
    assert anon.get("/api/auth/me").status_code == 401


def test_failed_logins_are_rate_limited(anon: TestClient, settings: Settings) -> None:
    for _ in range(settings.login_max_failures):
        assert sign_in(anon, "viewer-user", "wrong password").status_code == 401
    blocked = sign_in(anon, "viewer-user")  # even the right password waits now
    assert blocked.status_code == 429 and int(blocked.headers["retry-after"]) >= 1
    assert "try again" in blocked.json()["detail"]
    # Another user is not locked out by someone guessing this one.
    assert sign_in(anon, "admin-user").status_code == 200


def test_unknown_user_and_wrong_password_answer_alike(anon: TestClient) -> None:
    unknown, wrong = sign_in(anon, "nobody"), sign_in(anon, "admin-user", "nope nope")
    assert unknown.status_code == wrong.status_code == 401
    assert unknown.json() == wrong.json()


def test_admin_manages_users_with_versions(anon: TestClient, tokens: dict[str, str]) -> None:
    admin = bearer(tokens["admin"])
    added = anon.post("/api/users", json={"name": "carol", "role": "viewer"}, headers=admin)
    assert added.status_code == 201 and len(added.json()["password"]) >= 12
    user = added.json()["user"]
    assert sign_in(anon, "carol", added.json()["password"]).status_code == 200
    promoted = anon.patch(f"/api/users/{user['id']}", json={"version": 1, "role": "reviewer"}, headers=admin)
    assert promoted.status_code == 200 and promoted.json()["role"] == "reviewer"
    stale = anon.patch(f"/api/users/{user['id']}", json={"version": 1, "active": False}, headers=admin)
    assert stale.status_code == 409 and stale.json()["current"]["role"] == "reviewer"
    disabled = anon.patch(f"/api/users/{user['id']}", json={"version": 2, "active": False}, headers=admin)
    assert disabled.status_code == 200
    assert sign_in(anon, "carol", added.json()["password"]).status_code == 401
    assert anon.post("/api/users", json={"name": "Carol"}, headers=admin).status_code == 422


def test_last_admin_cannot_be_demoted(anon: TestClient, tokens: dict[str, str]) -> None:
    admin = bearer(tokens["admin"])
    me = anon.get("/api/auth/me", headers=admin).json()
    refused = anon.patch(f"/api/users/{me['id']}", json={"version": 1, "role": "viewer"}, headers=admin)
    assert refused.status_code == 422 and "last admin" in str(refused.json()["detail"])


def test_first_admin_is_created_once(settings: Settings) -> None:
    from app.migrate import upgrade_head

    upgrade_head(settings.db_url)
    with Session(engine_for(settings.db_url)) as session:
        created = ensure_first_admin(session=session)
        assert created is not None and created[0] == "admin" and len(created[1]) >= 12
        assert ensure_first_admin(session=session) is None
