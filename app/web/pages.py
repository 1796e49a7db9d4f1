"""HTML pages: Jinja2 templates over the JSON API, and the static files with content-hashed URLs."""

from __future__ import annotations

import hashlib
import mimetypes
from pathlib import Path
from typing import Any
from urllib.parse import quote, unquote, urlencode, urlsplit

from fastapi import APIRouter, Request
from fastapi.responses import HTMLResponse, Response
from fastapi.templating import Jinja2Templates
from sqlmodel import col, select

from app.models import Pair, Survey
from app.services.surveys import survey_classes
from app.web.deps import SessionDep

ROOT = Path(__file__).resolve().parents[2]
STATIC_DIR = ROOT / "static"
TEMPLATES_DIR = ROOT / "templates"
FILTER_KEYS = ("status", "cls", "iou_below", "has_auto", "has_manual", "disagree", "t_from", "t_to", "order")

router = APIRouter(include_in_schema=False)
templates = Jinja2Templates(directory=str(TEMPLATES_DIR))
_hashes: dict[Path, tuple[float, str]] = {}


def file_hash(path: Path) -> str:
    """Short content hash of a static file, recomputed only when its mtime changes."""
    mtime = path.stat().st_mtime
    cached = _hashes.get(path)
    if cached and cached[0] == mtime:
        return cached[1]
    digest = hashlib.sha256(path.read_bytes()).hexdigest()[:12]
    _hashes[path] = (mtime, digest)
    return digest


def static_url(rel: str) -> str:
    """URL of a static file that changes whenever its content does, so it can be cached forever."""
    return f"/static/{rel}?v={file_hash(STATIC_DIR / rel)}"


def import_map() -> dict[str, Any]:
    """Import map giving every ES module its hashed URL (imports inside modules use plain paths)."""
    imports = {
        f"/static/{p.relative_to(STATIC_DIR).as_posix()}": static_url(p.relative_to(STATIC_DIR).as_posix())
        for p in sorted((STATIC_DIR / "js").glob("*.js"))
    }
    return {"imports": imports}


templates.env.globals["static_url"] = static_url


def signed_in(request: Request) -> dict[str, Any] | None:
    """The caller the auth check resolved for this request, for the top bar."""
    principal = getattr(request.state, "principal", None)
    if principal is None:
        return None
    role = getattr(principal.role, "value", principal.role)
    return {"name": principal.name, "role": role, "kind": getattr(principal, "via", "")}


def render(
    request: Request, name: str, data: dict[str, Any], *, nav: str = "", status_code: int = 200, **extra: Any
) -> HTMLResponse:
    context = {
        "request": request,
        "data": data,
        "nav": nav,
        "import_map": import_map(),
        "user": signed_in(request),
        **extra,
    }
    response = templates.TemplateResponse(request, name, context, status_code=status_code)
    response.headers["Cache-Control"] = "no-cache"
    return response


def error_page(request: Request, status_code: int, title: str, message: str) -> HTMLResponse:
    return render(request, "error.html", {}, status_code=status_code, title=title, message=message)


def filter_query(request: Request) -> str:
    """The pair-list filters of the current URL, passed on unchanged to the API."""
    pairs = [(k, v) for k, v in request.query_params.multi_items() if k in FILTER_KEYS and v != ""]
    return urlencode(pairs)


NEXT_MAX_CHARS = 2000


def _unsafe_chars(text: str) -> bool:
    """Backslashes (browsers read them as '/'), control characters and white space (browsers drop
    tabs and newlines from URLs, so '/<tab>/evil.example' becomes '//evil.example')."""
    return any(c == "\\" or c.isspace() or ord(c) < 0x20 or 0x7F <= ord(c) < 0xA0 for c in text)


def safe_next(target: str | None) -> str:
    """Where to go after sign-in: a path on this server, normalised; anything else is "/".

    Only an absolute path passes: no scheme, no host, no '//' (a host to the browser), no backslash,
    control character or white space, in the text as sent or once percent-decoded (so '%5C' and
    '%2F%2F' are refused too). The path and query are re-encoded, so what the browser is sent is
    exactly the path that was checked.
    """
    if not target or len(target) > NEXT_MAX_CHARS:
        return "/"
    decoded = unquote(target)
    if _unsafe_chars(target) or _unsafe_chars(decoded):
        return "/"
    parts = urlsplit(target)
    if parts.scheme or parts.netloc or not parts.path.startswith("/"):
        return "/"
    if parts.path.startswith("//") or decoded.startswith("//") or unquote(parts.path).startswith("//"):
        return "/"
    path = quote(parts.path, safe="/%:@!$&'()*+,;=-._~")
    query = quote(parts.query, safe="=&%+/:,;@!$'()*-._~")
    return path + (f"?{query}" if query else "")


@router.get("/login", response_class=HTMLResponse)
def login_page(request: Request) -> HTMLResponse:
    return render(request, "login.html", {"next": safe_next(request.query_params.get("next"))})


@router.get("/", response_class=HTMLResponse)
def surveys_page(request: Request) -> HTMLResponse:
    return render(request, "surveys.html", {}, nav="surveys")


@router.get("/surveys/{survey_id}", response_class=HTMLResponse)
def survey_page(request: Request, survey_id: int, session: SessionDep) -> HTMLResponse:
    survey = session.get(Survey, survey_id)
    if survey is None:
        return error_page(
            request, 404, "Survey not found", f"There is no survey {survey_id}; it may have been deleted."
        )
    data = {
        "survey_id": survey_id,
        "survey_name": survey.name,
        "classes": survey_classes(session=session, survey_id=survey_id),
        "filter_query": filter_query(request),
    }
    return render(request, "survey.html", data, nav="surveys", filters=dict(request.query_params))


@router.get("/pairs/{pair_id}", response_class=HTMLResponse)
def review_page(request: Request, pair_id: int, session: SessionDep) -> HTMLResponse:
    pair = session.get(Pair, pair_id)
    if pair is None:
        return error_page(request, 404, "Pair not found", f"There is no pair {pair_id}.")
    survey = session.get(Survey, pair.survey_id)
    data = {
        "pair_id": pair_id,
        "pair_index": pair.index,
        "survey_id": pair.survey_id,
        "survey_name": survey.name if survey else "",
        "classes": survey_classes(session=session, survey_id=pair.survey_id),
        "filter_query": filter_query(request),
        "preset": request.query_params.get("preset"),
        "user": signed_in(request),
        # Viewers may look; the page keeps them from edits the server would refuse anyway.
        "can_edit": (signed_in(request) or {}).get("role", "admin") != "viewer",
    }
    return render(request, "review.html", data, nav="surveys")


@router.get("/dashboard", response_class=HTMLResponse)
def dashboard_all(request: Request, session: SessionDep) -> HTMLResponse:
    surveys = [
        {"id": s.id, "name": s.name} for s in session.exec(select(Survey).order_by(col(Survey.id))).all()
    ]
    return render(request, "dashboard.html", {"survey_id": None, "surveys": surveys}, nav="dashboard")


@router.get("/surveys/{survey_id}/dashboard", response_class=HTMLResponse)
def dashboard_survey(request: Request, survey_id: int, session: SessionDep) -> HTMLResponse:
    survey = session.get(Survey, survey_id)
    if survey is None:
        return error_page(request, 404, "Survey not found", f"There is no survey {survey_id}.")
    surveys = [
        {"id": s.id, "name": s.name} for s in session.exec(select(Survey).order_by(col(Survey.id))).all()
    ]
    data = {
        "survey_id": survey_id,
        "survey_name": survey.name,
        "surveys": surveys,
        "classes": survey_classes(session=session, survey_id=survey_id),
    }
    return render(request, "dashboard.html", data, nav="dashboard")


@router.get("/static/{rel:path}")
def static_file(rel: str, request: Request) -> Response:
    """Static files; a URL with the current content hash is cached for a year."""
    path = (STATIC_DIR / rel).resolve()
    if not path.is_file() or STATIC_DIR not in path.parents:
        return Response("not found", status_code=404, media_type="text/plain")
    digest = file_hash(path)
    etag = f'"{digest}"'
    cache = "public, max-age=31536000, immutable" if request.query_params.get("v") == digest else "no-cache"
    headers = {"ETag": etag, "Cache-Control": cache}
    if request.headers.get("if-none-match") == etag:
        return Response(status_code=304, headers=headers)
    media_type = (
        "text/javascript"
        if path.suffix == ".js"
        else mimetypes.guess_type(path.name)[0] or "application/octet-stream"
    )
    return Response(path.read_bytes(), media_type=media_type, headers=headers)
