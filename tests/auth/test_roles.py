"""Every route of the OpenAPI schema, and every page, with each role and anonymously: who gets 401/403."""

from __future__ import annotations

import re

import pytest
from fastapi.testclient import TestClient

from app.api.auth import pages_router
from app.web.pages import router as pages
from tests.support.accounts import bearer

# Written out here, apart from app.auth.ROUTE_ROLES, so a change to the policy has to change this too.
PUBLIC = {("POST", "/api/auth/login")}
ADMIN = {
    ("POST", "/api/surveys"),
    ("DELETE", "/api/surveys/{survey_id}"),
    ("GET", "/api/users"),
    ("POST", "/api/users"),
    ("PATCH", "/api/users/{user_id}"),
    ("POST", "/api/models"),
}
# Changes any signed-in user may make: their own session, password and tokens; jobs check the kind.
VIEWER_WRITES = {
    ("POST", "/api/auth/logout"),
    ("POST", "/api/auth/tokens"),
    ("DELETE", "/api/auth/tokens/{token_id}"),
    ("PUT", "/api/auth/password"),
    ("POST", "/api/jobs"),
}
RANK = {None: -1, "viewer": 0, "reviewer": 1, "admin": 2}
MISSING_ID = "999999"


def expected_role(method: str, path: str) -> str | None:
    if (method, path) in PUBLIC:
        return None
    if (method, path) in ADMIN:
        return "admin"
    if method in ("GET", "HEAD") or (method, path) in VIEWER_WRITES:
        return "viewer"
    return "reviewer"


def api_routes(app) -> list[tuple[str, str]]:  # type: ignore[no-untyped-def]
    schema = app.openapi()
    return sorted((method.upper(), path) for path, item in schema["paths"].items() for method in item)


def call(client: TestClient, method: str, path: str, headers: dict[str, str]):  # type: ignore[no-untyped-def]
    url = re.sub(r"\{[^}]+\}", MISSING_ID, path)
    kwargs: dict = {"headers": headers}  # type: ignore[type-arg]
    if method in ("POST", "PUT", "PATCH"):
        kwargs["json"] = {}
    return client.request(method, url, **kwargs)


@pytest.mark.parametrize("role", [None, "viewer", "reviewer", "admin"])
def test_every_api_route_checks_the_role(
    app, anon: TestClient, tokens: dict[str, str], role: str | None
) -> None:  # type: ignore[no-untyped-def]
    headers = bearer(tokens[role]) if role else {}
    routes = api_routes(app)
    assert len(routes) > 25, routes
    wrong = []
    for method, path in routes:
        needed = expected_role(method, path)
        status = call(anon, method, path, headers).status_code
        if needed is None:
            ok = status not in (401, 403)
        elif role is None:
            ok = status == 401
        elif RANK[role] < RANK[needed]:
            ok = status == 403
        else:
            ok = status not in (401, 403)
        if not ok or status >= 500:
            wrong.append(f"{method} {path} as {role or 'anonymous'}: {status} (needs {needed or 'nothing'})")
    assert not wrong, "\n".join(wrong)


def page_routes() -> list[tuple[str, str]]:
    out = []
    for router in (pages, pages_router):
        for route in router.routes:
            for method in sorted(getattr(route, "methods", ()) or ()):
                if method in ("GET", "POST") and not route.path.startswith("/static"):
                    out.append((method, route.path))
    return out


@pytest.mark.parametrize("role", [None, "viewer", "reviewer", "admin"])
def test_every_page_checks_the_role(anon: TestClient, tokens: dict[str, str], role: str | None) -> None:
    headers = {"Accept": "text/html", **(bearer(tokens[role]) if role else {})}
    wrong = []
    for method, path in page_routes():
        if method == "POST" or path == "/login":
            continue  # the login form itself is public
        response = anon.get(re.sub(r"\{[^}]+\}", MISSING_ID, path), headers=headers)
        needed = "admin" if path == "/admin" else "viewer"
        if role is None:
            ok = response.status_code == 303 and response.headers["location"].startswith("/login?next=")
        elif RANK[role] < RANK[needed]:
            ok = response.status_code == 403
        else:
            ok = response.status_code in (200, 404)
        if not ok:
            wrong.append(f"GET {path} as {role or 'anonymous'}: {response.status_code}")
    assert page_routes(), "no pages found"
    assert not wrong, "\n".join(wrong)


def test_viewer_exports_but_cannot_start_autolabel(
    anon: TestClient, tokens: dict[str, str], survey: dict
) -> None:  # type: ignore[type-arg]
    viewer = bearer(tokens["viewer"])
    autolabel = anon.post(
        "/api/jobs", json={"kind": "autolabel", "survey_id": survey["id"], "params": {}}, headers=viewer
    )
    assert autolabel.status_code == 403 and "reviewer" in autolabel.json()["detail"]
    export = anon.post(
        "/api/jobs", json={"kind": "export", "survey_id": survey["id"], "params": {}}, headers=viewer
    )
    assert export.status_code not in (401, 403), export.text


def test_viewer_cannot_edit_boxes_reviewer_can(
    anon: TestClient, tokens: dict[str, str], survey: dict
) -> None:  # type: ignore[type-arg]
    pair_id = anon.get(f"/api/surveys/{survey['id']}/pairs", headers=bearer(tokens["viewer"])).json()["data"][
        0
    ]["id"]
    body = {"modality": "sonar", "cls": "pot", "x0": 10, "y0": 20, "x1": 20, "y1": 40}
    refused = anon.post(f"/api/pairs/{pair_id}/boxes", json=body, headers=bearer(tokens["viewer"]))
    assert refused.status_code == 403
    made = anon.post(f"/api/pairs/{pair_id}/boxes", json=body, headers=bearer(tokens["reviewer"]))
    assert made.status_code == 201 and made.json()["user"] == "reviewer-user"
