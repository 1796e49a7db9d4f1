"""docker-compose.yml is a deployment a lab can start: checked as data (YAML), not run (no Docker here)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml
from sqlalchemy import make_url

from app.config import Settings

ROOT = Path(__file__).resolve().parents[2]


def _compose() -> dict[str, Any]:
    return yaml.safe_load((ROOT / "docker-compose.yml").read_text())  # type: ignore[no-any-return]


def _env(service: dict[str, Any]) -> dict[str, str]:
    env = service.get("environment", {})
    if isinstance(env, list):
        env = dict(item.split("=", 1) for item in env)
    return {k: str(v) for k, v in env.items()}


def test_services_images_and_commands() -> None:
    services = _compose()["services"]
    assert set(services) >= {"postgres", "redis", "web", "worker"}
    for name, service in services.items():
        assert "image" in service or "build" in service, f"service {name} has neither image nor build"
    assert services["postgres"]["image"].startswith("postgres:")
    assert services["redis"]["image"].startswith("redis:")
    # web builds the image the workers run; the Dockerfile it builds from exists and installs the app.
    assert services["web"]["build"] == "."
    assert services["worker"]["image"] == services["web"]["image"]
    dockerfile = (ROOT / "Dockerfile").read_text()
    assert "pip install" in dockerfile and "COPY migrations" in dockerfile
    assert services["web"]["command"][:2] == ["knots", "serve"]
    assert "0.0.0.0" in services["web"]["command"]
    assert any(str(p).endswith(":8000") for p in services["web"]["ports"])
    assert services["worker"]["command"] == ["knots", "worker"]
    for name in ("web", "worker"):
        assert {"postgres", "redis"} <= set(services[name]["depends_on"])


def test_app_settings_point_at_the_compose_servers() -> None:
    compose = _compose()
    services = compose["services"]
    known = {f"KNOTS_{name.upper()}" for name in Settings.model_fields}
    pg = _env(services["postgres"])
    for name in ("web", "worker"):
        env = _env(services[name])
        assert {k for k in env if k.startswith("KNOTS_")} <= known, f"{name} sets a variable the app ignores"
        url = make_url(env["KNOTS_DATABASE_URL"])
        assert url.drivername == "postgresql+psycopg"
        assert (url.host, url.username, url.password, url.database) == (
            "postgres", pg["POSTGRES_USER"], pg["POSTGRES_PASSWORD"], pg["POSTGRES_DB"]
        )
        assert env["KNOTS_QUEUE_URL"].startswith("redis://redis:")
        # The values parse as the app's settings.
        Settings(**{k.removeprefix("KNOTS_").lower(): v for k, v in env.items() if k.startswith("KNOTS_")})


def test_web_and_worker_share_the_data_directory() -> None:
    compose = _compose()
    services = compose["services"]
    mounts = {}
    for name in ("web", "worker"):
        data_dir = _env(services[name])["KNOTS_DATA_DIR"]
        volume = next(v.split(":")[0] for v in services[name]["volumes"] if v.split(":")[1] == data_dir)
        mounts[name] = volume
    assert mounts["web"] == mounts["worker"]
    assert mounts["web"] in compose["volumes"]  # a named volume, declared
    assert _env(services["web"])["KNOTS_DATA_DIR"] == _env(services["worker"])["KNOTS_DATA_DIR"]
