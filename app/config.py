"""Server settings, read from the environment (`KNOTS_*`) through pydantic-settings."""

from __future__ import annotations

import os
from functools import lru_cache
from pathlib import Path

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict


class Settings(BaseSettings):
    """Every setting has an environment variable `KNOTS_<NAME>`."""

    model_config = SettingsConfigDict(env_prefix="KNOTS_", extra="ignore")

    data_dir: Path = Field(default=Path("./knots-data"), description="images, cache and the database")
    database_url: str | None = Field(default=None, description="default: sqlite in data_dir/knots.db")
    upload_max_bytes: int = Field(default=4 * 1024**3, description="largest accepted upload")
    unzip_max_bytes: int = Field(default=16 * 1024**3, description="largest total size a zip may expand to")
    unzip_max_files: int = Field(default=500_000, description="most entries a zip may hold")
    workers: int = Field(default_factory=lambda: os.cpu_count() or 1, description="job worker processes")
    web_workers: int = Field(
        default_factory=lambda: 2 if (os.cpu_count() or 1) >= 2 else 1,
        ge=1,
        description="web server processes of `knots serve` (2 with two cores or more, else 1)",
    )
    chunk_pairs: int = Field(default=25, description="pairs per job chunk (one commit each)")
    max_gap_s: float = Field(default=0.05, description="largest sonar-optical timestamp gap for a pair")
    busy_timeout_ms: int = Field(default=30_000, description="how long a writer waits for the write lock")
    queue_url: str | None = Field(
        default=None, description="redis://host:6379/0: run jobs on `knots worker` processes (RQ)"
    )
    queue_name: str = Field(default="knots", description="the RQ queue (and Redis key prefix) of jobs")
    queue_depth: int = Field(default=64, ge=1, description="chunks of a job queued on Redis at a time")
    run_jobs: bool = Field(default=True, description="run the job dispatcher (in serve's parent process)")
    auth: bool = Field(default=True, description="require login (off only on loopback, --no-auth)")
    session_ttl_s: int = Field(default=7 * 24 * 3600, description="how long a browser login lasts")
    login_max_failures: int = Field(default=5, description="failed logins per user name per window")
    login_window_s: float = Field(default=60.0, description="the login rate-limit window")
    export_keep: int = Field(
        default=5, ge=0, description="exports kept per survey, newest first, when one finishes (0: all)"
    )
    export_max_age_days: float = Field(
        default=0, ge=0, description="exports older than this are deleted when one finishes (0: none)"
    )
    local_token: str | None = Field(
        default=None,
        description="without login: the per-run token every change must carry in X-CSRF-Token "
        "(`knots serve --no-auth` makes one; generated at start when unset)",
    )
    allowed_hosts: str = Field(
        default="",
        description="Host header names served besides localhost, 127.0.0.1 and [::1], comma-separated; "
        "always checked without login, with login only when set",
    )

    def host_names(self) -> list[str] | None:
        """The Host names the server answers, or None for any (login on, `allowed_hosts` unset)."""
        extra = [name.strip().lower() for name in self.allowed_hosts.split(",") if name.strip()]
        if self.auth and not extra:
            return None
        return ["localhost", "127.0.0.1", "[::1]", *extra]

    @property
    def db_url(self) -> str:
        if self.database_url:
            return self.database_url
        return _sqlite_url(str(self.data_dir), os.getcwd())

    @property
    def store_dir(self) -> Path:
        return self.data_dir / "store"

    @property
    def cache_dir(self) -> Path:
        return self.data_dir / "cache"

    @property
    def staging_dir(self) -> Path:
        return self.data_dir / "staging"

    @property
    def models_dir(self) -> Path:
        return self.data_dir / "models"

    def ensure_dirs(self) -> None:
        for path in (self.data_dir, self.store_dir, self.cache_dir, self.staging_dir, self.models_dir):
            path.mkdir(parents=True, exist_ok=True)


@lru_cache(maxsize=64)
def _sqlite_url(data_dir: str, cwd: str) -> str:
    """The database URL of a data directory; cached because every request asks (resolve() walks the path)."""
    return f"sqlite:///{(Path(cwd) / data_dir / 'knots.db').resolve()}"


@lru_cache
def get_settings() -> Settings:
    return Settings()
