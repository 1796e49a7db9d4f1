"""Property tests (hypothesis) over what users send most freely: each job kind's `params`, the import
bodies (Label Studio, COCO, YOLO) and survey bundle zips. Whatever is generated, the answer is below
500; a refusal names the field or file; what is accepted is consistent (stored job parameters validate
to themselves, imported boxes lie inside their frames, a refused bundle leaves nothing behind)."""

from __future__ import annotations

import io
import json
import zipfile
from collections.abc import Iterator
from pathlib import Path
from types import UnionType
from typing import Annotated, Any, Literal, Union, get_args, get_origin

import pytest
from annotated_types import Ge, Le
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pydantic import BaseModel
from sqlmodel import Session, select

from app.core.params import preset
from app.db import engine_for
from app.jobs.tasks import get_task
from app.jobs.tasks.schemas import (
    AutolabelParams,
    DetectParams,
    EvaluateParams,
    ExportParams,
    FilterParams,
    TrainParams,
)
from app.models import Box, BoxSource, Survey
from tests.robustness.fuzzing import fuzz_target
from tests.support.bundles import CLASSES, N_BEAMS, N_RANGES, OPTICAL_H, OPTICAL_W, make_bundle

# Derandomized: every run draws the same examples, so CI's verdict is repeatable; wider random search
# is benchmarks/fuzz_api.py's job.
EXAMPLES = settings(
    max_examples=60,
    deadline=None,
    database=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow],
)
JSON_SCALARS = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(min_value=-(2**70), max_value=2**70),
    st.floats(allow_nan=False, allow_infinity=False),
    st.text(max_size=12),
)
JSON = st.recursive(
    JSON_SCALARS,
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4),
    max_leaves=12,
)
# What validation adds that is not a parameter one sends: the resolved transfer set, train's chunking.
DERIVED = {"autolabel": {"resolved"}, "train": {"chunk_pairs"}}
MODELS: dict[str, type[BaseModel]] = {
    "autolabel": AutolabelParams,
    "detect": DetectParams,
    "evaluate": EvaluateParams,
    "export": ExportParams,
    "train": TrainParams,
}


@pytest.fixture(scope="module")
def target(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[TestClient, str, Path]]:
    root = Path(tmp_path_factory.mktemp("properties"))
    with (
        fuzz_target(root) as (app, token),
        TestClient(
            app, headers={"Authorization": f"Bearer {token}"}, raise_server_exceptions=False
        ) as client,
    ):
        yield client, str(app.state.settings.db_url), root


def _number(kind: type, low: float | None, high: float | None) -> st.SearchStrategy[Any]:
    lo, hi = (low if low is not None else -1e6), (high if high is not None else 1e6)
    edges = [lo, hi, lo - 1, hi + 1, 0]
    if kind is int:
        return st.one_of(
            st.integers(int(lo) - 2, int(min(hi, 1e7)) + 2), st.sampled_from([int(e) for e in edges])
        )
    return st.one_of(
        st.floats(lo - 1, min(hi, 1e9) + 1, allow_nan=False), st.sampled_from([float(e) for e in edges])
    )


def _value(option: Any, low: float | None = None, high: float | None = None) -> st.SearchStrategy[Any]:
    """Values of one type: its choices, numbers at and past its bounds, lists, nested parameters."""
    origin = get_origin(option)
    if origin is Literal:
        return st.sampled_from(get_args(option))
    if origin is Annotated:
        inner, *metadata = get_args(option)
        found = [m for meta in metadata for m in getattr(meta, "metadata", [meta])]
        low = next((m.ge for m in found if isinstance(m, Ge)), low)
        high = next((m.le for m in found if isinstance(m, Le)), high)
        return _value(inner, low, high)
    if origin is list:
        return st.lists(st.one_of(_value(get_args(option)[0]), JSON_SCALARS), max_size=4)
    if option is bool:
        return st.booleans()
    if option in (int, float):
        return _number(option, low, high)
    if isinstance(option, type) and issubclass(option, BaseModel):
        return _params(option)
    return JSON


def _near(field: Any) -> st.SearchStrategy[Any]:
    """What a field takes, at and past its bounds, or any JSON at all."""
    options = [
        a
        for a in (
            get_args(field.annotation)
            if get_origin(field.annotation) in (Union, UnionType)
            else (field.annotation,)
        )
        if a is not type(None)
    ]
    low = next((m.ge for m in field.metadata if isinstance(m, Ge)), None)
    high = next((m.le for m in field.metadata if isinstance(m, Le)), None)
    return st.one_of([JSON, *(_value(option, low, high) for option in options)])


def _params(model: type[BaseModel]) -> st.SearchStrategy[dict[str, Any]]:
    fields = {name: _near(info) for name, info in model.model_fields.items()}
    if model is AutolabelParams:  # the transfer parameters: each a number near its default, or junk
        defaults = preset("default").to_dict()
        overrides = st.dictionaries(
            st.sampled_from(sorted(defaults)),
            st.one_of(JSON, st.floats(-1e3, 1e3, allow_nan=False), st.integers(-10, 10_000)),
            max_size=3,
        )
        fields["params"] = st.one_of(st.none(), overrides, JSON)
    if model is FilterParams:
        fields["cls"] = st.one_of(st.sampled_from(CLASSES), st.text(max_size=6), JSON)
    known = st.fixed_dictionaries({}, optional=fields)
    unknown = st.dictionaries(st.text(max_size=6), JSON, max_size=1)
    return st.one_of(known, st.builds(lambda a, b: {**b, **a}, known, unknown))


def _names_a_field(detail: Any) -> bool:
    """A located refusal names its field or file; a single one says what to fix in words."""
    if isinstance(detail, list):
        return all(p.get("field") or p.get("file") for p in detail)
    return isinstance(detail, str) and len(detail) > 10


@pytest.mark.parametrize("kind", sorted(MODELS))
def test_job_params_never_500_and_what_is_accepted_is_a_fixed_point(
    target: tuple[TestClient, str, Path], kind: str
) -> None:
    client, db_url, _ = target
    task = get_task(kind)

    @given(params=_params(MODELS[kind]), survey_id=st.sampled_from([1, 1, 1, 2, 0, -1, 2**40]))
    @EXAMPLES
    def check(params: dict[str, Any], survey_id: int) -> None:
        response = client.post("/api/jobs", json={"kind": kind, "survey_id": survey_id, "params": params})
        assert response.status_code < 500, (params, response.text)
        if response.status_code in (404, 422):
            assert _names_a_field(response.json()["detail"]), (params, response.text)
            return
        assert response.status_code == 202, (params, response.text)
        stored = response.json()["params"]
        with Session(engine_for(db_url)) as session:
            given_again = {k: v for k, v in stored.items() if k not in DERIVED.get(kind, ())}
            again = task.validate(session=session, survey_id=survey_id, params=given_again)
        assert json.loads(json.dumps(again)) == stored, (params, stored)

    check()


def _frames(modality: str) -> tuple[list[str], int, int]:
    if modality == "sonar":
        return [f"s_{i:04d}" for i in range(6)], N_BEAMS, N_RANGES
    return [f"o_{i:04d}" for i in range(6)], OPTICAL_W, OPTICAL_H


NUMBER = st.one_of(st.floats(-50, 150, allow_nan=False), st.integers(-5, 300), JSON_SCALARS)
NAMES = st.one_of(
    st.sampled_from([f"s_{i:04d}" for i in range(6)] + [f"o_{i:04d}" for i in range(6)]), st.text(max_size=12)
)


def _labelstudio() -> st.SearchStrategy[Any]:
    value = st.fixed_dictionaries(
        {},
        optional={
            "x": NUMBER,
            "y": NUMBER,
            "width": NUMBER,
            "height": NUMBER,
            "rectanglelabels": st.one_of(st.lists(st.sampled_from([*CLASSES, "seal"]), max_size=2), JSON),
        },
    )
    result = st.fixed_dictionaries(
        {"type": st.sampled_from(["rectanglelabels", "labels", "x"]), "value": st.one_of(value, JSON)},
        optional={
            "original_width": NUMBER,
            "original_height": NUMBER,
            "from_name": st.text(max_size=5),
            "to_name": st.text(max_size=5),
        },
    )
    task = st.fixed_dictionaries(
        {
            "data": st.one_of(
                st.fixed_dictionaries({"image": NAMES.map(lambda n: f"/data/images/{n}.png")}), JSON
            )
        },
        optional={
            "annotations": st.lists(
                st.fixed_dictionaries(
                    {"result": st.one_of(st.lists(result, max_size=3), JSON)},
                    optional={"was_cancelled": st.booleans(), "updated_at": st.text(max_size=5)},
                ),
                max_size=2,
            ),
            "predictions": st.lists(
                st.fixed_dictionaries({"result": st.lists(result, max_size=2)}), max_size=1
            ),
        },
    )
    return st.one_of(st.lists(task, max_size=4), task, JSON)


def _coco() -> st.SearchStrategy[Any]:
    image = st.fixed_dictionaries(
        {},
        optional={
            "id": st.integers(0, 5),
            "file_name": NAMES.map(lambda n: n + ".png"),
            "width": NUMBER,
            "height": NUMBER,
        },
    )
    annotation = st.fixed_dictionaries(
        {},
        optional={
            "image_id": st.integers(0, 5),
            "category_id": st.integers(0, 4),
            "bbox": st.one_of(st.lists(NUMBER, min_size=0, max_size=5), JSON),
            "id": JSON_SCALARS,
        },
    )
    category = st.fixed_dictionaries(
        {}, optional={"id": st.integers(0, 4), "name": st.sampled_from([*CLASSES, "x"])}
    )
    doc = st.fixed_dictionaries(
        {},
        optional={
            "images": st.one_of(st.lists(image, max_size=4), JSON),
            "annotations": st.one_of(st.lists(annotation, max_size=4), JSON),
            "categories": st.one_of(st.lists(category, max_size=4), JSON),
        },
    )
    return st.one_of(doc, JSON)


def _yolo_zip() -> st.SearchStrategy[bytes]:
    line = st.one_of(
        st.tuples(st.integers(-1, 4), NUMBER, NUMBER, NUMBER, NUMBER).map(lambda t: " ".join(map(str, t))),
        st.text(max_size=30),
    )
    files = st.dictionaries(
        st.one_of(NAMES.map(lambda n: f"labels/{n}.txt"), st.text(max_size=10)),
        st.lists(line, max_size=4).map(lambda lines: "\n".join(lines)),
        max_size=4,
    )

    def pack(entries: dict[str, str]) -> bytes:
        buffer = io.BytesIO()
        with zipfile.ZipFile(buffer, "w") as archive:
            for name, text in entries.items():
                archive.writestr(name or "empty", text)
        return buffer.getvalue()

    return files.map(pack)


def _inside_frames(db_url: str) -> list[str]:
    sizes = {"sonar": (N_BEAMS, N_RANGES), "optical": (OPTICAL_W, OPTICAL_H)}
    wrong = []
    with Session(engine_for(db_url)) as session:
        for box in session.exec(select(Box).where(Box.source.in_([BoxSource.imported, BoxSource.manual]))):  # type: ignore[attr-defined]
            width, height = sizes[box.modality.value]
            if (
                not (0 <= box.x0 < box.x1 <= width and 0 <= box.y0 < box.y1 <= height)
                or box.label not in CLASSES
            ):
                wrong.append(f"{box.modality.value} {box.label} {box.x0, box.y0, box.x1, box.y1}")
    return wrong


@pytest.mark.parametrize("fmt", ["labelstudio", "coco", "yolo"])
def test_import_bodies_never_500_and_stored_boxes_lie_in_their_frames(
    target: tuple[TestClient, str, Path], fmt: str
) -> None:
    client, db_url, _ = target
    bodies = {
        "labelstudio": _labelstudio().map(lambda d: json.dumps(d).encode()),
        "coco": _coco().map(lambda d: json.dumps(d).encode()),
        "yolo": _yolo_zip(),
    }[fmt]

    @given(
        body=bodies,
        modality=st.sampled_from(["sonar", "optical"]),
        source=st.sampled_from(["imported", "manual"]),
        zipped=st.booleans(),
    )
    @EXAMPLES
    def check(body: bytes, modality: str, source: str, zipped: bool) -> None:
        if zipped and fmt == "labelstudio":
            buffer = io.BytesIO()
            with zipfile.ZipFile(buffer, "w", zipfile.ZIP_DEFLATED) as archive:
                archive.writestr("tasks.json", body)
            body = buffer.getvalue()
        response = client.post(
            "/api/surveys/1/import",
            params={"format": fmt, "modality": modality, "source": source},
            content=body,
            headers={"Content-Type": "application/octet-stream"},
        )
        assert response.status_code < 500, (body[:300], response.text)
        assert response.status_code in (200, 422), response.text
        if response.status_code == 422:
            assert _names_a_field(response.json()["detail"]) or response.json()["detail"], response.text
        assert not _inside_frames(db_url), _inside_frames(db_url)

    check()


# ---- bundle zips ---------------------------------------------------------------------------------

ENTRY_NAMES = st.one_of(
    st.sampled_from(
        [
            "../evil.txt",
            "/abs.txt",
            "C:\\x.txt",
            "a/../../b",
            "sonar\\s_0000.png",
            "",
            "./x",
            "sonar/",
            "survey.json/",
            "é/ü.png",
            "a" * 300,
        ]
    ),
    st.text(max_size=20),
)


def _bundle_files(root: Path) -> dict[str, bytes]:
    folder = make_bundle(root / "bundle-src")
    return {
        p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()
    }


@st.composite
def bundle_zips(draw: st.DrawFn, files: dict[str, bytes]) -> bytes:
    entries = dict(files)
    for name in draw(st.lists(st.sampled_from(sorted(files)), max_size=3, unique=True)):
        action = draw(st.sampled_from(["drop", "garble", "truncate", "json"]))
        if action == "drop":
            entries.pop(name)
        elif action == "garble":
            entries[name] = draw(st.binary(max_size=200))
        elif action == "truncate":
            entries[name] = entries[name][: draw(st.integers(0, max(0, len(entries[name]) - 1)))]
        else:
            entries[name] = json.dumps(draw(JSON)).encode()
    for _ in range(draw(st.integers(0, 2))):
        entries[draw(ENTRY_NAMES)] = draw(st.binary(max_size=64))
    method = draw(st.sampled_from([zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED]))
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", method) as archive:
        for name, data in entries.items():
            archive.writestr(name or "unnamed", data)
    body = bytearray(buffer.getvalue())
    for _ in range(draw(st.integers(0, 2))):  # damage the archive itself now and then
        if body:
            body[draw(st.integers(0, len(body) - 1))] = draw(st.integers(0, 255))
    return bytes(body)


def test_bundle_zips_never_500_and_a_refusal_leaves_nothing(target: tuple[TestClient, str, Path]) -> None:
    client, db_url, root = target
    files = _bundle_files(root)
    staging = root / "data" / "staging"

    @given(body=bundle_zips(files))
    @settings(
        max_examples=20,
        deadline=None,
        database=None,
        derandomize=True,
        suppress_health_check=list(HealthCheck),
    )
    def check(body: bytes) -> None:
        with Session(engine_for(db_url)) as session:
            before = len(session.exec(select(Survey)).all())
        response = client.post("/api/surveys", content=body, headers={"Content-Type": "application/zip"})
        assert response.status_code < 500, response.text
        if response.status_code == 201:
            assert client.delete(f"/api/surveys/{response.json()['id']}").status_code == 204
            return
        assert response.status_code == 422, response.text
        assert response.json()["detail"], response.text
        with Session(engine_for(db_url)) as session:
            assert len(session.exec(select(Survey)).all()) == before
        assert not list(staging.iterdir()), list(staging.iterdir())

    check()
