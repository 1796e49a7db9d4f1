"""Sign-in hardening: where the login sends the browser afterwards, what a password change ends,
and that the API description follows the API's login rule."""

from __future__ import annotations

import re

from fastapi.testclient import TestClient

from tests.support.accounts import bearer

PASSWORD = "correct horse battery"
# Every one of these would leave the site in some browser (or smuggle a host past a naive check).
OFF_SITE = [
    "/\\evil.example",
    "\\\\evil.example",
    "/\\/evil.example",
    "//evil.example",
    "///evil.example",
    "https://evil.example/",
    "javascript:alert(1)",
    "/\t/evil.example",
    "/\n/evil.example",
    "/\r\n/evil.example",
    "/\x00/evil.example",
    "/ /evil.example",
    "/%5Cevil.example",
    "/%5cevil.example",
    "/%2F/evil.example",
    "/%2f%2fevil.example",
    "%2F%2Fevil.example",
    "/%09/evil.example",
    "evil.example",
    "",
]
SAME_SITE = {
    "/surveys/1": "/surveys/1",
    "/surveys/1?status=reviewed&cls=pot": "/surveys/1?status=reviewed&cls=pot",
    "/pairs/3?preset=paper": "/pairs/3?preset=paper",
    "/dashboard": "/dashboard",
}


def login_form(client: TestClient, target: str):  # type: ignore[no-untyped-def]
    return client.post("/login", data={"name": "viewer-user", "password": PASSWORD, "next": target})


def test_sign_in_never_redirects_off_site(anon: TestClient) -> None:
    wrong = []
    for target in OFF_SITE:
        response = login_form(anon, target)
        page = anon.get("/login", params={"next": target})
        hidden = re.search(r'name="next" value="([^"]*)"', page.text)
        if response.status_code != 303 or response.headers["location"] != "/":
            where = response.headers.get("location")
            wrong.append(f"POST /login next={target!r}: {response.status_code} {where}")
        if hidden is None or hidden.group(1) != "/":
            wrong.append(f"GET /login next={target!r}: the form carries {hidden and hidden.group(1)!r}")
    assert not wrong, "\n".join(wrong)
    for target, expected in SAME_SITE.items():  # a path on this site still comes back
        response = login_form(anon, target)
        assert response.status_code == 303 and response.headers["location"] == expected


def sign_in(client: TestClient, name: str, password: str = PASSWORD) -> str:
    response = client.post("/api/auth/login", json={"name": name, "password": password})
    assert response.status_code == 200, response.text
    return str(response.json()["csrf_token"])


def test_password_change_ends_the_other_sessions(app, tokens: dict[str, str]) -> None:  # type: ignore[no-untyped-def]
    with TestClient(app) as laptop, TestClient(app) as phone:
        sign_in(phone, "reviewer-user")
        csrf = sign_in(laptop, "reviewer-user")
        assert phone.get("/api/auth/me").status_code == 200
        changed = laptop.put(
            "/api/auth/password",
            json={"current": PASSWORD, "new": "a new long password"},
            headers={"X-CSRF-Token": csrf},
        )
        assert changed.status_code == 204, changed.text
        assert phone.get("/api/auth/me").status_code == 401  # the other browser is signed out
        assert laptop.get("/api/auth/me").json()["name"] == "reviewer-user"  # this one stays
        assert phone.post(
            "/api/auth/login", json={"name": "reviewer-user", "password": PASSWORD}
        ).status_code == 401
        sign_in(phone, "reviewer-user", "a new long password")


def test_wrong_current_password_changes_nothing(anon: TestClient, tokens: dict[str, str]) -> None:
    wrong = anon.put(
        "/api/auth/password",
        json={"current": "not it at all", "new": "a new long password"},
        headers=bearer(tokens["viewer"]),
    )
    assert wrong.status_code == 422 and "current password" in str(wrong.json()["detail"])
    sign_in(anon, "viewer-user")


def test_api_description_needs_a_sign_in(anon: TestClient, tokens: dict[str, str]) -> None:
    for path in ("/openapi.json", "/docs", "/redoc"):
        assert anon.get(path).status_code == 401, path
        browser = anon.get(path, headers={"Accept": "text/html"})
        assert browser.status_code == 303 and browser.headers["location"].startswith("/login?next="), path
        shown = anon.get(path, headers=bearer(tokens["viewer"]))
        assert shown.status_code == 200, path
    assert "/api/surveys" in anon.get("/openapi.json", headers=bearer(tokens["viewer"])).json()["paths"]
