"""Images with ETag and Cache-Control: sonar polar/fan, optical raw/undistorted, stages, thumbnails."""

from __future__ import annotations

from fastapi import APIRouter, Request, Response
from fastapi.responses import FileResponse

from app.services.images import ImageFile, optical_image, sonar_image, stage_image, thumbnail
from app.web.deps import SessionDep, SettingsDep

router = APIRouter(prefix="/api/pairs/{pair_id}", tags=["images"])


def _respond(request: Request, image: ImageFile) -> Response:
    etag = f'"{image.etag}"'
    # Frames never change for a URL; derived views that depend on boxes or parameters revalidate.
    cache = "private, max-age=86400" if image.immutable else "no-cache"
    headers = {"ETag": etag, "Cache-Control": cache}
    if etag in [t.strip() for t in request.headers.get("if-none-match", "").split(",")]:
        return Response(status_code=304, headers=headers)
    return FileResponse(image.path, media_type=image.media_type, headers=headers)


@router.get("/image/sonar", response_class=FileResponse)
def sonar(
    pair_id: int, request: Request, session: SessionDep, settings: SettingsDep, view: str = "polar"
) -> Response:
    return _respond(request, sonar_image(session=session, settings=settings, pair_id=pair_id, view=view))


@router.get("/image/optical", response_class=FileResponse)
def optical(
    pair_id: int, request: Request, session: SessionDep, settings: SettingsDep, undistort: int = 0
) -> Response:
    return _respond(
        request, optical_image(session=session, settings=settings, pair_id=pair_id, undistort=bool(undistort))
    )


@router.get("/image/stage/{stage}", response_class=FileResponse)
def stage(
    pair_id: int,
    stage: str,
    request: Request,
    session: SessionDep,
    settings: SettingsDep,
    view: str = "polar",
    preset: str | None = None,
) -> Response:
    """A preprocessing stage, with the parameters of the pair's automatic boxes unless `preset` is given."""
    return _respond(
        request,
        stage_image(
            session=session, settings=settings, pair_id=pair_id, stage=stage, view=view, preset_name=preset
        ),
    )


@router.get("/thumb", response_class=FileResponse)
def thumb(pair_id: int, request: Request, session: SessionDep, settings: SettingsDep) -> Response:
    return _respond(request, thumbnail(session=session, settings=settings, pair_id=pair_id))
